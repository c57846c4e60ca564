"""How long an authenticated WebSocket may stay open: until its credential ends.

The tutor socket and the 3D view relay each hold a ``SocketLifetime``. It listens on the
user's credential channel (``backend.auth.revocation``) and ends the socket with close code
4401 when the session or token that opened it is revoked; it re-checks the credential in the
database at once (a revocation published before the subscription was confirmed is not
missed), then every ``RECHECK_S`` and at the credential's expiry. A driving 3D view also ends
(4403) when the tutor's robot is released: the ``released`` event on the user's channel.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import random
from typing import Any

from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool
from starlette.websockets import WebSocket

from backend.auth.revocation import Credential, why_ended
from backend.db import utcnow
from backend.queue import service as queue_service
from backend.queue import signals
from backend.teleop.hub import Client, Hub

log = logging.getLogger("dfactory.teleop")
REVOKED = 4401  # the credential ended: sign in again
RELEASED = 4403  # the view drove a robot that is no longer the user's
# A lost pub/sub message (Redis reconnecting) delays a close by at most about this long.
RECHECK_S = 30.0


class SocketLifetime(Client):
    """Watches one socket's credential (and, for a driving view, its robot).

    A hub watcher that forwards nothing to the socket: it only reads the events.
    ``ended`` is set once, with ``close_code`` and ``close_reason`` for the close frame.
    """

    def __init__(
        self, websocket: WebSocket, credential: Credential, *, drives_robot: str | None = None
    ) -> None:
        super().__init__(websocket)
        self.credential = credential
        self.drives_robot = drives_robot
        self.ended = asyncio.Event()
        self.close_code, self.close_reason = 1000, ""
        self._hub: Hub = websocket.app.state.hub
        self._session_factory = websocket.app.state.session_factory
        self._channels = [signals.credentials_channel(credential.user_id)]
        if drives_robot is not None:
            self._channels.append(signals.user_channel(credential.user_id))
        self._watchdog: asyncio.Task[None] | None = None

    # The hub hands every watcher each event; this one keeps none of them.
    def send_encoded(self, text: bytes) -> None:
        pass

    def offer_state(self, text: bytes) -> None:
        pass

    def on_event(self, event: dict[str, Any]) -> None:
        if self.credential.ended_by(event):
            self.end(REVOKED, f"signed out: {event.get('reason') or 'credentials revoked'}")
        elif event.get("type") == "released" and self.drives_robot is not None:
            self.end(
                RELEASED, f"robot {self.drives_robot} was released; this view no longer drives it"
            )

    def end(self, code: int, reason: str) -> None:
        if self.ended.is_set():
            return
        # A close reason is at most 123 bytes of UTF-8.
        self.close_code, self.close_reason = code, reason.encode()[:123].decode(errors="ignore")
        self.ended.set()

    async def start(self) -> None:
        """Subscribe, then check the credential in the background from now on."""
        for channel in self._channels:
            await self._hub.watch(channel, self)
        self._watchdog = asyncio.get_running_loop().create_task(self._watch())

    async def stop(self) -> None:
        if self._watchdog is not None:
            self._watchdog.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._watchdog
        for channel in self._channels:
            await self._hub.unwatch(channel, self)

    async def _watch(self) -> None:
        while not self.ended.is_set():
            try:
                ended = await run_in_threadpool(self._check)
            except Exception:
                log.exception("checking a socket's credential failed; retrying")
                ended = None
            if ended is not None:
                self.end(*ended)
                return
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.ended.wait(), self._next_check_s())

    def _next_check_s(self) -> float:
        # Spread over ±20 %, so sockets opened together do not query together.
        recheck_s = RECHECK_S * random.uniform(0.8, 1.2)
        expires_at = self.credential.expires_at
        if expires_at is None:
            return recheck_s
        # Just past the expiry, so the check sees it expired.
        return max(0.05, min(recheck_s, (expires_at - utcnow()).total_seconds() + 0.05))

    def _check(self) -> tuple[int, str] | None:
        with self._session_factory() as db:
            return self._reason_to_end(db)

    def _reason_to_end(self, db: Session) -> tuple[int, str] | None:
        why = why_ended(db, self.credential)
        if why is not None:
            return REVOKED, f"signed out: {why}"
        if self.drives_robot is not None:
            session = queue_service.active_session(db, self.credential.user_id)
            if session is None or session.robot_id != self.drives_robot:
                return RELEASED, f"robot {self.drives_robot} is no longer yours to drive"
        return None
