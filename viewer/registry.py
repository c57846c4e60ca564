"""Where viewer processes announce themselves, and how the API picks one for a robot.

| key                | kind             | semantics                                          |
| ------------------ | ---------------- | -------------------------------------------------- |
| ``viewer:registry``| hash url → JSON  | one entry per viewer process: the fleet shards it  |
|                    |                  | serves (null = all), open views, heartbeat         |

A viewer refreshes its entry every second and deletes it on a clean stop; an entry whose
heartbeat is older than `VIEWER_TIMEOUT_S` is ignored, so a crashed viewer drops out.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import orjson

REGISTRY_KEY = "viewer:registry"
HEARTBEAT_PERIOD_S = 1.0
VIEWER_TIMEOUT_S = 5.0


@dataclass(frozen=True)
class ViewerEntry:
    """One viewer process as the registry shows it.

    Attributes:
        url: ``ws://host:port`` the API connects to.
        shards: fleet shards it serves; None serves every shard.
        views: connections it currently serves.
        heartbeat_at: UNIX time of the last refresh in [s].
    """

    url: str
    shards: tuple[int, ...] | None
    views: int
    heartbeat_at: float

    def serves(self, shard: int) -> bool:
        return self.shards is None or shard in self.shards

    def online(self, now_s: float, timeout_s: float = VIEWER_TIMEOUT_S) -> bool:
        return now_s - self.heartbeat_at <= timeout_s


def encode_entry(shards: tuple[int, ...] | None, views: int, **extra: Any) -> bytes:
    return orjson.dumps({"shards": shards, "views": views, "heartbeat_at": time.time(), **extra})


def decode_registry(raw: Mapping[Any, Any]) -> list[ViewerEntry]:
    """Parse ``HGETALL viewer:registry`` (bytes keys and values, as redis-py returns them)."""
    entries = []
    for key, value in raw.items():
        data = orjson.loads(value)
        shards = data.get("shards")
        entries.append(
            ViewerEntry(
                url=key.decode() if isinstance(key, bytes) else str(key),
                shards=None if shards is None else tuple(int(s) for s in shards),
                views=int(data.get("views", 0)),
                heartbeat_at=float(data.get("heartbeat_at", 0.0)),
            )
        )
    return sorted(entries, key=lambda e: e.url)


def pick_viewer(entries: list[ViewerEntry], shard: int, now_s: float) -> ViewerEntry | None:
    """The live viewer serving ``shard`` with the fewest open views, or None."""
    candidates = [e for e in entries if e.online(now_s) and e.serves(shard)]
    return min(candidates, key=lambda e: (e.views, e.url)) if candidates else None
