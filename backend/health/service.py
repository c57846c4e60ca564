"""Probe each component with a short timeout; one failing component degrades the report."""

from __future__ import annotations

import time
from typing import Any

import redis
from sqlalchemy import text
from sqlalchemy.orm import Session, sessionmaker

from backend.health.schemas import ComponentHealth, HealthReport
from sim_fleet import bus


def database_health(factory: sessionmaker[Session]) -> ComponentHealth:
    try:
        with factory() as db:
            db.execute(text("SELECT 1"))
        return ComponentHealth(status="ok", detail=None)
    except Exception as exc:
        return ComponentHealth(status="failing", detail=f"{type(exc).__name__}: {exc}")


def redis_health(client: redis.Redis) -> ComponentHealth:
    try:
        client.ping()
        return ComponentHealth(status="ok", detail=None)
    except redis.RedisError as exc:
        return ComponentHealth(status="failing", detail=f"{type(exc).__name__}: {exc}")


def fleet_health(client: redis.Redis, heartbeat_timeout_s: float) -> ComponentHealth:
    try:
        entries = bus.decode_registry(client.hgetall(bus.ROBOTS_KEY))
    except redis.RedisError as exc:
        return ComponentHealth(status="failing", detail=f"registry unreadable: {exc}")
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


def workers_health(celery_app: Any, timeout_s: float = 1.0) -> ComponentHealth:
    try:
        replies = celery_app.control.ping(timeout=timeout_s) or []
    except Exception as exc:
        return ComponentHealth(status="failing", detail=f"{type(exc).__name__}: {exc}")
    names = sorted(name for reply in replies for name in reply)
    return ComponentHealth(status="ok" if names else "failing", detail={"workers": names})


def health_report(components: dict[str, ComponentHealth]) -> HealthReport:
    ok = all(c.status == "ok" for c in components.values())
    return HealthReport(status="ok" if ok else "degraded", components=components)
