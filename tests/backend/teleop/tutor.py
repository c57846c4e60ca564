"""A minimal tutor client over the real WebSocket protocol, for tests."""

from __future__ import annotations

import json
import time
from typing import Any

from websockets.sync.client import ClientConnection, connect


class Tutor:
    def __init__(self, api_url: str, token: str) -> None:
        ws_url = api_url.replace("http://", "ws://") + "/api/teleop/ws"
        self.ws: ClientConnection = connect(
            ws_url, additional_headers={"Authorization": f"Bearer {token}"}, open_timeout=10
        )
        self.seq = 0
        self.last_state: dict[str, Any] | None = None

    def send(self, **message: Any) -> None:
        self.ws.send(json.dumps(message))

    def wait_for(self, kind: str, timeout_s: float = 10.0, **match: Any) -> dict[str, Any]:
        """Read messages until one of ``type == kind`` (and matching fields) arrives."""
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(f"no {kind!r} message {match} within {timeout_s} s")
            message = json.loads(self.ws.recv(timeout=remaining))
            if message["type"] == "state":
                self.last_state = message
            if message["type"] == kind and all(message.get(k) == v for k, v in match.items()):
                return message

    def command(self, **fields: Any) -> int:
        self.seq += 1
        self.send(type="command", seq=self.seq, t_client=time.time() * 1000.0, **fields)
        return self.seq

    def close(self) -> None:
        self.ws.close()
