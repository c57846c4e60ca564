"""A scripted viewer client for tests: opens a robot's 3D view like a browser and drags gizmos."""

from __future__ import annotations

import contextlib
import threading
import time
from typing import Any

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

from tests.factories import bearer
from viewer import wire


class ViewerHand:
    """A view of one robot over the viser protocol, with frames read on a background thread."""

    def __init__(self, url: str, token: str | None) -> None:
        self.ws: ClientConnection = connect(
            url,
            additional_headers=bearer(token) if token else {},
            subprotocols=[wire.subprotocol()],  # type: ignore[list-item]
            max_size=None,
            open_timeout=10,
        )
        with contextlib.suppress(ConnectionClosed):  # a refused view closes at once
            self.ws.send(wire.camera_message())
        self.gizmos: dict[str, dict[str, Any]] = {}
        self.moves: list[float] = []
        self.names: set[str] = set()
        self.closed: tuple[int, str] | None = None
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        try:
            for frame in self.ws:
                assert isinstance(frame, bytes)
                body = wire.decode_frame(frame)
                self.names.update(m.get("name", "") for m in body["messages"])
                self.gizmos.update(wire.created(body, "TransformControlsMessage"))
                if "batched_positions" in wire.updated_nodes(body).get("/robot/box", set()):
                    self.moves.append(time.monotonic())
        except ConnectionClosed:
            pass
        self.closed = (self.ws.close_code or 1006, self.ws.close_reason or "")

    def wait_gizmo(self, name: str, timeout_s: float = 10.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while name not in self.gizmos:
            if time.monotonic() > deadline:
                raise TimeoutError(f"no gizmo {name!r} in the view; saw {sorted(self.names)}")
            time.sleep(0.02)
        return self.gizmos[name]

    def drag(
        self,
        name: str,
        start: tuple[float, float, float],
        end: tuple[float, float, float],
        wxyz: tuple[float, float, float, float],
        seconds: float,
    ) -> None:
        """Grab gizmo ``name`` and move it in a straight line from ``start`` to ``end``."""
        owner = self.wait_gizmo(name).get("owner", "")
        self.ws.send(wire.gizmo_message("start", name, owner))
        steps = max(2, int(seconds / 0.03))
        for k in range(steps + 1):
            s = k / steps
            pose = tuple(a + s * (b - a) for a, b in zip(start, end, strict=True))
            self.ws.send(wire.gizmo_message("update", name, owner, pose, wxyz))  # type: ignore[arg-type]
            time.sleep(seconds / steps)
        self.ws.send(wire.gizmo_message("end", name, owner))

    def close(self) -> None:
        self.ws.close()
        self._reader.join(timeout=5)
