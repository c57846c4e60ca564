"""Byte-for-byte WebSocket relay between a browser and a viewer process.

The API has already authenticated the browser; the upstream handshake carries the signed
ticket. viser's subprotocol (``viser-v<version>``) is passed through so the versions are still
checked end to end. Each direction awaits its send, so a slow browser slows its own upstream
socket and viser coalesces that view's pending updates (latest wins) instead of queueing.
The relay also ends when its ``Ending`` says so (the user's credential ended, or the robot a
driving view drove was released), with that close code and reason.

viser speaks msgpack in binary frames only: a text frame from the browser is never forwarded,
the view closes with 1003. A binary frame the viewer cannot decode closes it there with 1007,
passed on here (docs/protocol.md).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from typing import Protocol

import websockets
from starlette.websockets import WebSocket, WebSocketDisconnect, WebSocketState
from websockets.asyncio.client import ClientConnection, connect
from websockets.typing import Subprotocol

log = logging.getLogger("dfactory.viewer")
# viser allows large messages (renders, big meshes); the relay must not be the limit.
MAX_MESSAGE_BYTES = 50 * 1024 * 1024
UNAVAILABLE = 1013  # "try again later": viser's client reconnects on its own
REFUSED = 4403  # the viewer refused the ticket
UNSUPPORTED_DATA = 1003  # a text frame, which viser never reads
# Close codes of the viewer's passed on to the browser as they are; any other ends as 1000.
PASSED_ON = frozenset({UNSUPPORTED_DATA, 1007})


class Ending(Protocol):
    """Says when a relayed socket must close, and with which code and reason."""

    ended: asyncio.Event
    close_code: int
    close_reason: str


async def relay(browser: WebSocket, upstream_url: str, ending: Ending | None = None) -> None:
    """Connect upstream, accept the browser with the same subprotocol and pump both ways.

    Runs until either side closes or ``ending.ended`` is set.
    """
    offered = [Subprotocol(p) for p in browser.scope.get("subprotocols", [])]
    try:
        upstream = await connect(
            upstream_url,
            subprotocols=offered or None,
            compression=None,
            max_size=MAX_MESSAGE_BYTES,
            open_timeout=5,
        )
    except websockets.InvalidStatus as exc:
        # The viewer refused the handshake: its ticket check failed (403), which no retry
        # fixes (the API and the viewer disagree on DFACTORY_SECRET_KEY, or the clock).
        log.warning("viewer %s refused the ticket: %s", upstream_url.split("?")[0], exc)
        await browser.accept()
        forbidden = exc.response.status_code == 403
        await browser.close(
            code=REFUSED if forbidden else UNAVAILABLE,
            reason="the viewer refused the ticket" if forbidden else "the viewer is unavailable",
        )
        return
    except (OSError, TimeoutError, websockets.InvalidHandshake) as exc:
        log.warning("viewer %s unreachable: %s", upstream_url.split("?")[0], exc)
        await browser.accept()
        await browser.close(code=UNAVAILABLE, reason="the viewer is unavailable; retrying")
        return
    await browser.accept(subprotocol=upstream.subprotocol)
    down = asyncio.create_task(_downstream(upstream, browser))
    up: asyncio.Task[tuple[int, str] | None] = asyncio.create_task(_upstream(browser, upstream))
    ended = ending.ended if ending is not None else asyncio.Event()
    stop = asyncio.create_task(ended.wait())
    try:
        await asyncio.wait({down, up, stop}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in (down, up, stop):
            task.cancel()
        await asyncio.gather(down, up, stop, return_exceptions=True)
        code = upstream.close_code
        reason = upstream.close_reason or ""
        refused = None if up.cancelled() or up.exception() is not None else up.result()
        if refused is not None:
            code, reason = refused
        if ending is not None and ended.is_set():
            code, reason = ending.close_code, ending.close_reason
        await upstream.close()
        if code is None or not (code >= 4000 or code in PASSED_ON):
            code = 1000
        if browser.client_state is WebSocketState.CONNECTED:
            with contextlib.suppress(RuntimeError, WebSocketDisconnect):
                await browser.close(code=code, reason=reason)


async def _downstream(upstream: ClientConnection, browser: WebSocket) -> None:
    with contextlib.suppress(websockets.ConnectionClosed):
        async for message in upstream:
            if isinstance(message, bytes):
                await browser.send_bytes(message)
            else:
                await browser.send_text(message)


async def _upstream(browser: WebSocket, upstream: ClientConnection) -> tuple[int, str] | None:
    """Forward the browser's binary frames; returns the close a text frame calls for."""
    with contextlib.suppress(websockets.ConnectionClosed, WebSocketDisconnect):
        while True:
            message = await browser.receive()
            if message["type"] == "websocket.disconnect":
                return None
            data = message.get("bytes")
            if data is None:
                return UNSUPPORTED_DATA, "text frames are not supported; viser sends binary"
            await upstream.send(data)
    return None
