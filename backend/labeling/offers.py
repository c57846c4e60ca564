"""Soft, short-lived offers: which labeler was given which episode by ``/api/label/next``.

Without them every labeler asking while the oldest episode is being labeled would get that
same episode, and it would end far above its target. An offer is no lock: the queue
prefers episodes whose current labels plus others' live offers are below target, and
falls back to the oldest one below target when every episode is taken, so nobody waits.
Offers expire after ``OFFER_TTL_S`` and are released when the label arrives. They live in
Redis (one hash per kind and episode: labeler id → expiry, Unix seconds); when Redis does
not answer the queue still works, without them.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence

import redis

log = logging.getLogger(__name__)

# About the time a labeler spends on one item; after it the offer is forgotten.
OFFER_TTL_S = 120


def _key(kind: str, episode_id: str) -> str:
    return f"label:offers:{kind}:{episode_id}"


def taken_by_others(
    client: redis.Redis, kind: str, episode_ids: Sequence[str], labeler_id: int
) -> dict[str, int]:
    """Live offers of each episode to labelers other than ``labeler_id``."""
    if not episode_ids:
        return {}
    now = time.time()
    try:
        pipe = client.pipeline(transaction=False)
        for episode_id in episode_ids:
            pipe.hgetall(_key(kind, episode_id))
        found = pipe.execute()
    except redis.RedisError as exc:
        log.warning("label offers unavailable (%s); the queue goes on without them", exc)
        return {}
    me = {str(labeler_id), str(labeler_id).encode()}  # with or without decode_responses
    return {
        episode_id: sum(1 for who, until in held.items() if who not in me and float(until) > now)
        for episode_id, held in zip(episode_ids, found, strict=True)
    }


def offer(client: redis.Redis, kind: str, episode_id: str, labeler_id: int) -> None:
    """Note that ``labeler_id`` was given the episode, for ``OFFER_TTL_S``."""
    key = _key(kind, episode_id)
    try:
        pipe = client.pipeline(transaction=False)
        pipe.hset(key, str(labeler_id), time.time() + OFFER_TTL_S)
        pipe.expire(key, OFFER_TTL_S)
        pipe.execute()
    except redis.RedisError as exc:
        log.warning("label offer not stored (%s)", exc)


def release(client: redis.Redis, kind: str, episode_id: str, labeler_id: int) -> None:
    """The labeler's label arrived: it counts now, the offer no longer."""
    try:
        client.hdel(_key(kind, episode_id), str(labeler_id))
    except redis.RedisError as exc:
        log.warning("label offer not released (%s); it expires by itself", exc)
