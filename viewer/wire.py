"""A minimal viser wire-protocol client: what the benchmark and tests use instead of a browser.

Server → client frames are ``[8 B msgpack length][8 B compressed length][zstd(msgpack)]``
followed by raw binary buffers (viser's hybrid format); the msgpack body holds
``{"messages": [...], "timestampSec": perf_counter of the sender, ...}``. Client → server
messages are plain msgpack maps with a ``type``. The client must send a camera message before
the server treats it as connected.
"""

from __future__ import annotations

import importlib.metadata
import threading
from typing import Any

import msgpack
import zstandard

# A zstd decompressor must not be shared between threads.
_local = threading.local()


def _pack(message: dict[str, Any]) -> bytes:
    packed: bytes = msgpack.packb(message)
    return packed


def subprotocol() -> str:
    """The subprotocol viser's server accepts: its own version."""
    return f"viser-v{importlib.metadata.version('viser')}"


def decode_frame(frame: bytes) -> dict[str, Any]:
    """One server → client frame as its msgpack body (binary arrays stay placeholders)."""
    inner_len = int.from_bytes(frame[0:8], "little")
    compressed_len = int.from_bytes(frame[8:16], "little")
    decompressor = getattr(_local, "zstd", None)
    if decompressor is None:
        decompressor = _local.zstd = zstandard.ZstdDecompressor()
    inner = decompressor.decompress(frame[16 : 16 + compressed_len], max_output_size=inner_len)
    body: dict[str, Any] = msgpack.unpackb(inner, raw=False, strict_map_key=False)
    return body


def camera_message(
    position: tuple[float, float, float] = (-0.75, 0.0, 1.75),
    look_at: tuple[float, float, float] = (0.55, 0.0, 0.82),
) -> bytes:
    """A viewer camera report; the first one makes the server run its connect callbacks."""
    return _pack(
        {
            "type": "ViewerCameraMessage",
            "wxyz": [1.0, 0.0, 0.0, 0.0],
            "position": list(position),
            "fov": 1.2,
            "near": 0.01,
            "far": 100.0,
            "image_height": 480,
            "image_width": 640,
            "look_at": list(look_at),
            "up_direction": [0.0, 0.0, 1.0],
        }
    )


def gizmo_message(
    phase: str,
    name: str,
    owner: str,
    position: tuple[float, float, float] = (0.0, 0.0, 0.0),
    wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0),
) -> bytes:
    """What a browser sends while dragging transform controls ``name``.

    Args:
        phase: "start", "update" (with the new pose) or "end".
        owner: the scope the controls belong to, as stamped on their creation message.
    """
    kinds = {
        "start": "TransformControlsDragStartMessage",
        "update": "TransformControlsUpdateMessage",
        "end": "TransformControlsDragEndMessage",
    }
    if phase not in kinds:
        raise ValueError(f"phase {phase!r}; expected one of {sorted(kinds)}")
    body: dict[str, Any] = {"type": kinds[phase], "name": name, "owner": owner}
    if phase == "update":
        body.update(position=list(position), wxyz=list(wxyz))
    return _pack(body)


def created(body: dict[str, Any], message_type: str) -> dict[str, dict[str, Any]]:
    """Scene node name → creation message of type ``message_type`` in one decoded frame."""
    return {m["name"]: m for m in body.get("messages", ()) if m.get("type") == message_type}


def updated_nodes(body: dict[str, Any]) -> dict[str, set[str]]:
    """Scene node name → properties updated in one decoded frame."""
    out: dict[str, set[str]] = {}
    for message in body.get("messages", ()):
        if message.get("type") == "SceneNodeUpdateMessage":
            out.setdefault(message["name"], set()).update(message["updates"])
    return out
