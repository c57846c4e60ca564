"""Probe each component with a short timeout; one failing component degrades the report.

Every probe is bounded: the database through a dedicated engine with connect, pool and
statement timeouts, Redis through a client with a socket timeout. Workers are seen through
the heartbeats they write to Redis (`workers.heartbeat`), never through a broker round trip.
"""

from __future__ import annotations

import math
import time
from typing import Any

import redis
from sqlalchemy import create_engine, text
from sqlalchemy.engine import Engine
from sqlalchemy.pool import NullPool

from backend.health.schemas import ComponentHealth, HealthReport
from sim_fleet import bus
from workers.heartbeat import HEARTBEAT_KEY, HEARTBEAT_TIMEOUT_S, decode_beats


def _failing(exc: BaseException, what: str | None = None) -> ComponentHealth:
    reason = f"{type(exc).__name__}: {exc}".splitlines()[0]
    return ComponentHealth(status="failing", detail=f"{what}: {reason}" if what else reason)


def probe_engine(database_url: str, timeout_s: float) -> Engine:
    """An engine for health probes only: no pool to wait on, every step bounded by ``timeout_s``
    [s]. Separate from the API's engine, so a probe never queues behind requests."""
    if database_url.startswith("sqlite"):
        return create_engine(
            database_url,
            connect_args={"check_same_thread": False, "timeout": timeout_s},
            poolclass=NullPool,
        )
    return create_engine(
        database_url,
        poolclass=NullPool,
        connect_args={
            "connect_timeout": max(1, math.ceil(timeout_s)),
            "options": f"-c statement_timeout={int(timeout_s * 1000)}",
        },
    )


def database_health(engine: Engine) -> ComponentHealth:
    try:
        with engine.connect() as conn:
            conn.execute(text("SELECT 1"))
        return ComponentHealth(status="ok", detail=None)
    except Exception as exc:
        return _failing(exc)


def redis_health(client: redis.Redis) -> ComponentHealth:
    try:
        client.ping()
        return ComponentHealth(status="ok", detail=None)
    except redis.RedisError as exc:
        return _failing(exc)


def fleet_health(client: redis.Redis, heartbeat_timeout_s: float) -> ComponentHealth:
    try:
        entries = bus.decode_registry(client.hgetall(bus.ROBOTS_KEY))
    except redis.RedisError as exc:
        return _failing(exc, "registry unreadable")
    now = time.time()
    online = [e for e in entries if e.online(now, heartbeat_timeout_s)]
    shards = sorted({e.shard for e in online})
    by_state: dict[str, int] = {}
    for entry in online:
        by_state[entry.state] = by_state.get(entry.state, 0) + 1
    detail: dict[str, Any] = {
        "robots_online": len(online),
        "robots_offline": len(entries) - len(online),
        "shards_online": shards,
        "states": by_state,
    }
    return ComponentHealth(status="ok" if online else "failing", detail=detail)


def workers_health(
    client: redis.Redis, heartbeat_timeout_s: float = HEARTBEAT_TIMEOUT_S
) -> ComponentHealth:
    """Workers whose heartbeat is at most ``heartbeat_timeout_s`` [s] old are alive."""
    try:
        beats = decode_beats(client.hgetall(HEARTBEAT_KEY))
    except redis.RedisError as exc:
        return _failing(exc, "worker heartbeats unreadable")
    now = time.time()
    alive = [b.name for b in beats if b.alive(now, heartbeat_timeout_s)]
    stale = [b.name for b in beats if not b.alive(now, heartbeat_timeout_s)]
    return ComponentHealth(
        status="ok" if alive else "failing", detail={"workers": alive, "stale": stale}
    )


def health_report(components: dict[str, ComponentHealth], checked_at: float) -> HealthReport:
    ok = all(c.status == "ok" for c in components.values())
    return HealthReport(
        status="ok" if ok else "degraded", components=components, checked_at=checked_at
    )
